"""ued_ros.bag imports no rclpy (docs/ARCHITECTURE.md): rclpy is only read_bag's fallback."""

import subprocess
import sys


def test_bag_imports_no_rclpy():
    code = ('import sys, ued_ros.bag, ued_ros.bag.__main__\n'
            'bad = sorted(m for m in sys.modules if m.startswith(("rclpy", "ued_ros.ros")))\n'
            'assert not bad, bad\n')
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
