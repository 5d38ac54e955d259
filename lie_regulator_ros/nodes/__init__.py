"""Thin rclpy node wrappers around the math core."""
