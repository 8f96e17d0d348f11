"""Data for training and evaluation: procedural object sets (and, later, grasp datasets)."""
