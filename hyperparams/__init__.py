"""The default hyperparameters of the sb3-course algorithms, in the rl-zoo3 format (one yml file per algorithm)."""
