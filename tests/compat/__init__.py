"""Checks against other projects' own code (LeRobot), run in venvs of their own."""
