"""Labels without a human: from one frame's geometry, and carried back from nearer views."""
