"""rfc: adaptive regional feedback control of robot manipulators, on Pinocchio."""

__version__ = "0.1.0"
