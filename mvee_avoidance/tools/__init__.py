"""Command-line tools (console scripts) that are not nodes."""
