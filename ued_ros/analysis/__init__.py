"""Analysis of finished runs: evaluations, reports and diagnoses (pure Python, no rclpy)."""
