"""The README's Python examples run as written, and its shell examples name real commands and options."""

import pathlib
import re
import shlex

import pytest

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), flags=re.S)


def test_python_example_runs_as_written(capsys):
    (code,) = _blocks("python")
    namespace: dict = {}
    exec(compile(code, str(README), "exec"), namespace)
    r = namespace["r"]
    # the example's sweep: three directions, each below the capturability limit and above zero
    assert (r.max_push_mps > 0).all()
    assert (r.max_push_mps <= r.capture_limit_mps).all()
    assert not namespace["traj"].fallen.any()
    assert capsys.readouterr().out.count("\n") >= 4  # every print ran


def test_shell_examples_parse():
    """Every `flexjax ...` line of the README's shell blocks is accepted by the CLI's parser."""
    from flexjax.cli import build_parser
    from sims import cli as sims_cli
    from tuning import cli as tuning_cli

    parser, tune_parser, sim_parser = build_parser(), tuning_cli.build_parser(), sims_cli.parser()
    lines = [ln for block in _blocks("bash") for ln in block.splitlines()]
    commands = []
    for ln in lines:
        for part in ln.split("#")[0].split("&&"):
            words = shlex.split(part)
            while words and "=" in words[0]:  # environment assignments before the command
                words = words[1:]
            if words and words[0] == "flexjax":
                commands.append(words[1:])
    assert ["sweep", "--out", "runs/sweep"] in commands  # the quick start's main job
    for argv in commands:
        try:
            if argv[:1] == ["tune"]:
                tune_parser.parse_args(argv[1:])
            elif argv[:1] == ["sim"]:
                sim_parser.parse_args(argv[1:])
            else:
                parser.parse_args(argv)
        except SystemExit as e:  # argparse exits on an unknown option
            pytest.fail(f"flexjax {' '.join(argv)}: rejected by the parser ({e})")


ROOT = README.parent
RESULTS = ROOT / "docs" / "results"


def _sweep_rows(experiment: str) -> dict:
    """(method, direction) -> row of docs/results/<experiment>/sweep.csv, with the paper-size table's
    own-timing limits (timing_limits.csv) merged in where the sweep predates that column."""
    import csv

    rows = {(r["method"], float(r["direction_deg"])): r for r in csv.DictReader(open(RESULTS / experiment / "sweep.csv"))}
    extra = RESULTS / experiment / "timing_limits.csv"
    if extra.exists():
        for r in csv.DictReader(open(extra)):
            rows[(r["method"], float(r["direction_deg"]))]["timing_limit_mps"] = r["fixed_timing_limit_mps"]
    return rows


def _same(text: str, value: str) -> bool:
    if text == "inf" or value == "inf":
        return text == value
    decimals = len(text.split(".")[1]) if "." in text else 0
    return abs(float(text) - float(value)) <= 0.5 * 10 ** -decimals + 1e-12


def test_readme_headline_table_matches_the_result_files():
    """Every cell of the README's table of maximum pushes is its sweep file's value, rounded."""
    sizes = [_sweep_rows(e) for e in ("default", "fine", "paper")]
    rows = [ln for ln in README.read_text().splitlines() if re.match(r"\| \d+ \| 0\.\d{3} \|", ln)]
    assert len(rows) >= 10
    for ln in rows:
        cells = [c.strip().strip("*") for c in ln.strip("|").split("|")]
        d = float(cells[0])
        for i, rows_of in enumerate(sizes):
            var, fix, lim = cells[1 + 3 * i: 4 + 3 * i]
            assert _same(var, rows_of[("variable", d)]["max_push_mps"]), (d, i, var)
            assert _same(fix, rows_of[("fixed", d)]["max_push_mps"]), (d, i, fix)
            assert _same(lim, rows_of[("variable", d)]["capture_limit_mps"]), (d, i, lim)


LABELS = {  # docs/results.md row label -> (methods, sweep.csv column)
    "variable [m/s]": (("variable",), "max_push_mps"),
    "fixed [m/s]": (("fixed",), "max_push_mps"),
    "search [m/s]": (("search",), "max_push_mps"),
    "search with the swing choice [m/s]": (("search_swing",), "max_push_mps"),
    "exact [m/s]": (("exact",), "max_push_mps"),
    "max push, both methods [m/s]": (("variable", "fixed"), "max_push_mps"),
    "capture limit [m/s]": (("variable", "fixed"), "capture_limit_mps"),
    "capture limit, search [m/s]": (("search",), "capture_limit_mps"),
    "capture limit, either foot stepping [m/s]": (("search_swing",), "timing_limit_mps"),
    "capture limit, alternating feet [m/s]": (("search_swing",), "capture_limit_mps"),
    "capture limit, exact [m/s]": (("exact",), "capture_limit_mps"),
    "fixed timing's own limit [m/s]": (("fixed",), "timing_limit_mps"),
    "recovery at the common push [s]": (("variable", "fixed"), "recovery_time_common_s"),
    "recovery at the common push, variable [s]": (("variable",), "recovery_time_common_s"),
    "recovery at the common push, fixed [s]": (("fixed",), "recovery_time_common_s"),
}


def test_results_page_tables_match_the_result_files():
    """Every table of docs/results.md is its experiment's files, rounded: no stale figure survives a re-run."""
    experiment, directions, checked = None, None, 0
    for ln in (ROOT / "docs" / "results.md").read_text().splitlines():
        if ln.startswith("## "):
            found = re.findall(r"\(`(\w+)`", ln)
            experiment = found[0] if found else None
        elif ln.startswith("| direction [deg] |"):
            directions = [float(c) for c in ln.strip("|").split("|")[1:]]
        elif ln.startswith("| ") and not ln.startswith("|---") and directions is not None:
            label, *cells = [c.strip() for c in ln.strip("|").split("|")]
            assert label in LABELS, f"unknown row label {label!r} in docs/results.md"
            methods, column = LABELS[label]
            rows = _sweep_rows(experiment)
            for d, cell in zip(directions, cells, strict=True):
                for m in methods:
                    assert _same(cell, rows[(m, d)][column]), (experiment, label, d, cell, rows[(m, d)][column])
            checked += 1
        elif not ln.startswith("|"):
            directions = None
    assert checked >= 15


TUNING_LABELS = {"tracking (the start)": "start", "the paper's Table 2": "paper", "gradient tuner (a1..a5)": "gradient",
                 "CMA-ES": "cmaes", "random search": "random"}
TUNING_COLUMNS = (("heldout", "mean_fraction_of_limit"), ("heldout", "min_fraction_of_limit"),
                  ("train", "mean_fraction_of_limit"))


#: The README's table of two runs side by side: '| weights | on the grid: held out | training | exact landing: ...',
#: each held-out cell 'mean / min'
TUNING_PAIR = ("| weights | on the grid: held out |", ("tune", "tune_landing"))


def _tuning_tables(text: str, default: str | None):
    """(experiment, label, cells, phases) of every row of the tuning tables ('| weights | held-out mean | ...', or
    `TUNING_PAIR`'s two runs side by side) in a page; the experiment is the section's (`## ... (`name`)`), else
    `default`. phases: [(push phase, mean, min)] of a last column 'pushed 0.1 / 0.3 s into the step: mean (min)',
    whose cells read '0.707 (0.394) / 0.537 (0.337)'."""
    experiment, inside, pair, phases = default, False, False, []
    for ln in text.splitlines():
        if ln.startswith("## "):
            found = re.findall(r"\(`(\w+)`", ln)
            experiment = found[0] if found else default
        elif ln.startswith("| weights | held-out mean |") or ln.startswith(TUNING_PAIR[0]):
            inside, pair = True, ln.startswith(TUNING_PAIR[0])
            found = re.findall(r"pushed ([\d. /]+) s into the step", ln)
            phases = found[0].split(" / ") if found else []
        elif inside and ln.startswith("| ") and not ln.startswith("|---"):
            label, *cells = [c.strip().strip("*") for c in ln.strip("|").split("|")]
            at = [(p, m, lo) for p, (m, lo) in zip(phases, re.findall(r"([\d.]+) \(([\d.]+)\)", cells[-1]),
                                                   strict=True)] if phases else []
            cells = [re.sub(r"\s*\(.*\)$", "", c).strip("*") for c in cells[:len(cells) - bool(phases)]]
            if not pair:  # cells: '0.768 / 0.555 (the start)' -> '0.768 / 0.555'
                yield experiment, label, cells, at
                continue
            for run, (held, train) in zip(TUNING_PAIR[1], (cells[:2], cells[2:]), strict=True):
                yield run, label, [x.strip().strip("*") for x in held.split("/")] + [train.strip("*")], at
        elif not ln.startswith("|"):
            inside = False


def test_tuning_tables_match_their_summaries():
    """Every cell of the tuning tables (README, docs/results.md) is its run's summary.json, rounded."""
    import json

    checked = 0
    for page, default in ((README, "tune"), (ROOT / "docs" / "results.md", None)):
        for experiment, label, cells, phases in _tuning_tables(page.read_text(), default):
            assert label in TUNING_LABELS, f"unknown tuning row {label!r} in {page.name}"
            s = json.load(open(RESULTS / experiment / "summary.json"))["settings"][TUNING_LABELS[label]]
            for cell, (part, key) in zip(cells, TUNING_COLUMNS, strict=True):
                assert _same(cell, str(s[part][key])), (page.name, experiment, label, key, cell, s[part][key])
            for p, mean, low in phases:
                at = s["phases"][p]
                assert _same(mean, str(at["mean_fraction_of_limit"])) and _same(low, str(at["min_fraction_of_limit"])), \
                    (page.name, experiment, label, p, mean, low, at)
                checked += 1
            checked += 1
    assert checked >= 15  # the tables' rows (and their phase cells)


def test_biped_table_matches_its_result_file():
    """The README's robot / LIP / LIP-from-the-robot's-state table is docs/results/mjx_sweep/table.csv, rounded."""
    import csv

    with open(ROOT / "docs" / "results" / "mjx_sweep" / "table.csv") as f:
        table = {(r["method"], float(r["direction_deg"])): r for r in csv.DictReader(f)}
    lines = README.read_text().splitlines()
    header = next(ln for ln in lines if ln.startswith("  | direction [deg] |"))  # the indented table
    directions = [float(c) for c in header.strip().strip("|").split("|")[1:]]
    checked = 0
    for ln in lines:
        m = re.match(r"\s*\| robot / LIP / LIP from the robot's state, (\w+) \[m/s\] \|", ln)
        if not m:
            continue
        cells = [c.strip() for c in ln.strip().strip("|").split("|")[1:]]
        for d, cell in zip(directions, cells, strict=True):
            robot, lip, same = (c.strip() for c in cell.split("/"))
            row = table[(m.group(1), d)]
            assert _same(robot, row["robot_max_push_mps"]) and _same(lip, row["lip_max_push_mps"]), (m.group(1), d)
            assert _same(same, row["lip_from_robot_state_mps"]), (m.group(1), d)
        checked += 1
    assert checked == 2
