"""``python -m smcspo``: the ``smcspo`` command line (the console script's twin).

Participants of a run are started as ``python -P -m smcspo ROLE ...``: ``-P``
keeps the working folder off the import path, so a user's own ``plant.py`` or
``controller.py`` there can never shadow the project's modules.
"""

import sys

from smcspo.orchestrator.commands.cli import main

sys.exit(main())
