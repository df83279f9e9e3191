"""LeRobot-format datasets, splits, and (first frame, last frame, instruction) triples."""
