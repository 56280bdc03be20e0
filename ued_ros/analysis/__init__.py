"""Analysis of finished runs: checks and reports over their records (pure: no rclpy)."""
