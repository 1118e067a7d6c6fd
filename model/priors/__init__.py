"""2D prior sources: the trained multi-task backbone and the ground-truth oracle."""
