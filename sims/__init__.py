"""MJX models and simulations for flexjax (the 12-DoF biped plant); filled by the MJX issue."""
