"""The scripted controller of the ``drill`` task (see ``tasks/drill.py``), rolled out once.

    python scripts/task_drill.py [--policy scripted|random] [--grain dem|rft] [--rrd FILE] [--test] ...

Options as ``graindrill task`` (``tasks/rollout.py``) (this is it with the domain fixed and the scripted
policy by default); ``--rrd FILE`` writes a Rerun recording of the episode.
"""

from __future__ import annotations

import sys

from graindrill.tasks.rollout import main

if __name__ == "__main__":
    sys.exit(main("drill", default_policy="scripted"))
