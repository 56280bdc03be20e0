"""The robot side: observation mapping, the deploy controller and the robot stand-in (pure Python)."""
