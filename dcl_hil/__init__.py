"""dcl_hil: a hardware-in-the-loop bench for decentralized cooperative localization."""

__version__ = "0.1.0"
