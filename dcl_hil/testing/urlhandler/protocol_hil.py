"""`serial.serial_for_url("hil://…")`: the handler module pyserial imports for the scheme."""

from dcl_hil.testing.hil_url import Serial

__all__ = ["Serial"]
