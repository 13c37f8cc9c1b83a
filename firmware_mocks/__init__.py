"""Firmware mocks: device state machines that speak the real wire protocols.

They know the wire formats (through the same sans-I/O codecs the drivers use) and the small
source interfaces in `firmware_mocks.device`; they never import PyBullet, so analytic sources
(a circular room, a wheel turning at constant speed) are enough to test them.
"""
