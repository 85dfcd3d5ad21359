"""One exception root for what a user can get wrong; each also inherits the matching built-in.

The CLI turns any ``EscooterError`` into one line on stderr and exit status 2 (no traceback).
"""


class EscooterError(Exception):
    """Root of the errors escooter-sil reports to its user."""


class ScenarioError(EscooterError, ValueError):
    """A scenario file that cannot be read or does not validate."""


class DbcError(EscooterError, ValueError):
    """A DBC file that cannot be loaded or lacks what the boards need."""


class BusError(EscooterError, OSError):
    """A bus that cannot be opened (unknown spec, missing or down interface, permissions)."""


class OutputError(EscooterError, OSError):
    """An output folder or file that cannot be written, or would overwrite a run."""


class LogReadError(EscooterError, OSError):
    """A recorded log that cannot be read."""


class RunError(EscooterError, RuntimeError):
    """A run that could not complete (a board died, the master never balanced...)."""


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the main thread is, so a run stops as on Ctrl-C: nodes reaped,
    what was recorded kept, summary.json written (``hil.cli.main`` installs the handler)."""


class ClusterError(EscooterError, ConnectionError):
    """A Dask cluster that cannot be reached, or that has no workers."""


class CampaignError(EscooterError, ValueError):
    """A campaign output folder that belongs to another campaign, or is no folder at all."""


class NvmError(EscooterError, ValueError):
    """An ECU's NVM file (``--nvm DIR``) that is corrupted or not one of ours."""
