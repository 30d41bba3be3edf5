"""Surgical robot arm models (dVRK PSM, Raven II) in Pinocchio: `robots.load(name) -> Robot`."""

from robots.model import Robot, RobotError, builtin_names, load

__all__ = ["Robot", "RobotError", "builtin_names", "load"]
