"""Runtime: wire protocol, transports, orchestrator, participants and the CLI."""

__version__ = "0.1.0"
