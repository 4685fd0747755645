"""Weight tuning for flexjax (gradient-based and black-box); the package holds no tuners yet."""
