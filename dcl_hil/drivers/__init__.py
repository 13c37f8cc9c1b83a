"""Device drivers: sans-I/O protocol cores plus thin pyserial / python-can I/O."""
