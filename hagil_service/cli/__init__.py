"""Command-line interface: `hagil <command>`; each command lives in its own module."""
