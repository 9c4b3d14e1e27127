"""A logger that records what a node would log, for tests of the log-once behaviour."""

__all__ = ['RecordingLogger']


class RecordingLogger:
    """Stands in for a node's logger in its ProblemLog: records (level, text) lines."""

    def __init__(self):
        self.lines = []

    def error(self, text):
        self.lines.append(('error', text))

    def warning(self, text):
        self.lines.append(('warning', text))

    warn = warning

    def info(self, text):
        self.lines.append(('info', text))

    def problems(self):
        """Return the error and warning lines, in order."""
        return [text for level, text in self.lines if level in ('error', 'warning')]
