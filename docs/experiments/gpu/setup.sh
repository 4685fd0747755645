#!/bin/bash
# Prepare a checkout for runs on a GPU machine: wheels of flexjax's dependencies for its Python 3.12 into .whl/,
# and the run scripts into .gpurun/ (both kept out of git through .git/info/exclude).
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
mkdir -p .git/info
for p in /.whl/ /.gpurun/; do grep -qxF "$p" .git/info/exclude 2>/dev/null || echo "$p" >> .git/info/exclude; done
plat=""
for n in 28 27 24 17 31 34; do plat="$plat --platform manylinux_2_${n}_x86_64"; done
plat="$plat --platform manylinux2014_x86_64 --platform manylinux1_x86_64"
# jaxopt (the OSQP backend), matplotlib and its needs (plots), the bench's reference solvers, MJX and the tuner
for w in jaxopt==0.8.5 matplotlib==3.11.2 contourpy==1.3.3 cycler==0.12.1 fonttools==4.69.1 kiwisolver==1.5.1 \
         pyparsing==3.3.4 python-dateutil==4.0.0 six==1.17.0 proxsuite==0.8.0 qpsolvers==4.13.0 quadprog==0.1.14 \
         osqp==1.1.3 daqp==0.11.0 \
         mujoco-core==4.2.0 mujoco-mjx==4.2.0 absl-py==2.5.1 etils==1.15.0 fsspec==2026.9.0 glfw==2.11.1 \
         pyopengl==4.0.0 trimesh==5.2.5 zipp==4.1.2 optax==0.2.9 cmaes==0.13.1; do
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp $plat -d .whl "$w"
done
mkdir -p .gpurun
cp docs/experiments/gpu/{env,sweep,bench_qp,breakdown,headline,search,refine_width,mjx}.sh .gpurun/
du -sh .whl
