"""pyserial looks up `hil://` here (`serial.protocol_handler_packages`): see `protocol_hil`."""
