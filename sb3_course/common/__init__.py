"""Building blocks shared by the sb3-course algorithms."""
