"""autonav: neural architecture search for the visual encoder of navigation agents (Auto-Navigator)."""

__version__ = "0.1.0"
