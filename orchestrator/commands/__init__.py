"""One module per ``smcspo`` subcommand; each defines ``register(subparsers)``.

A command module imports heavy dependencies (PyBullet, Zenoh, fmpy, Rerun)
inside its handler, not at import time, so ``smcspo --help`` stays fast.
"""
