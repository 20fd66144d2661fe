"""socialav: socially compatible automated-vehicle control in mixed traffic (Ozkan & Ma)."""

__version__ = "0.1.0"
