"""The scripted controller of the ``survey`` task (see ``tasks/survey.py``), rolled out once.

    python scripts/task_survey.py [--policy scripted|random] [--grain dem|rft] [--rrd FILE] [--test] ...

Options as ``graindrill task`` (``tasks/rollout.py``) (this is it with the domain fixed and the scripted
policy by default); ``--rrd FILE`` writes a Rerun recording of the episode.
"""

from __future__ import annotations

import sys

from graindrill.tasks.rollout import main

if __name__ == "__main__":
    sys.exit(main("survey", default_policy="scripted"))
