"""Roll out a policy on a graindrill dm-control task (the same as ``graindrill task``).

    python scripts/task_rollout.py DOMAIN [--policy random|scripted] [--grain dem|rft] ...

The code lives in ``tasks/rollout.py`` (``graindrill.tasks.rollout``, shipped in the wheel);
``graindrill task --help`` lists the options.
"""

from __future__ import annotations

import sys

from graindrill.tasks.rollout import main

if __name__ == "__main__":
    sys.exit(main(prog="task_rollout.py"))
