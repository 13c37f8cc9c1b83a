"""The bench: the PyBullet world, its sources, and the wiring of firmware mocks to transports."""
