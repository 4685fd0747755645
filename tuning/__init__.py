"""Weight tuning for the largest recoverable pushes: a differentiable surrogate of the maximum
recoverable push (`tuning.surrogate`), the batched true metric (`tuning.metric`), the gradient tuner
and its black-box baselines (`tuning.tune`, `flexjax tune`) and their report (`tuning.report`)."""
