"""Weight tuning for flexjax (gradient-based and black-box); filled by the tuning issue."""
