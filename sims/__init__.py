"""MJX models and simulations for flexjax (a 12-DoF biped plant); the package holds no models yet."""
