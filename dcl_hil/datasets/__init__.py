"""Real-data loaders (UTIAS MRCLAM)."""
