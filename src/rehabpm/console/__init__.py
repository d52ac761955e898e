"""The operator console: a web application for therapists and engineers (docs/console.md)."""
