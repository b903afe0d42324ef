"""Thin rclpy adapters: message conversions, parameters, the explorer and fake-robot nodes."""
