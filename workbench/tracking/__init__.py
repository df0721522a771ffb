"""Actuator tracking: what the actuators can really do with the references they are given."""

from workbench.tracking.base import TrackedMotion, Tracker
from workbench.tracking.ruckig_tracker import RuckigTracker

__all__ = ["RuckigTracker", "TrackedMotion", "Tracker"]
