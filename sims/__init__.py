"""MJX models and simulations for flexjax: the paper's 12-DoF biped (`robot`), its leg kinematics, the walking
controller that executes flexjax plans on it (`walker`), the biped as a closed-loop plant (`plant`) and its
closed-loop runs (`walk`)."""
