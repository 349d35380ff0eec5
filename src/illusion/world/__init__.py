"""The world: the truth the agents model (towers, signal law, the robot's motion)."""
