"""Thin rclpy nodes: one ``Node`` subclass per module, each with a ``main(args=None)``."""
