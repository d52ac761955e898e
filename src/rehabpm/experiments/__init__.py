"""Running deployments on the twin, and the paper's experiments."""
