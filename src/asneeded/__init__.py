"""asneeded: assist-as-needed robotic rehabilitation."""

__version__ = "0.1.0"
