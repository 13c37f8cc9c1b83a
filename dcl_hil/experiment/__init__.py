"""The paper's experiment end to end: record trials through the byte path, replay every method."""
