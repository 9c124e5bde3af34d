"""The ``datagen`` command's thread wait policy (``datagen.cli.THREAD_WAIT_POLICY``)."""
import os
import subprocess
import sys

import pytest

from datagen import cli

_READ_BACK = ("import os, sys; from datagen import cli; cli.build_parser = None\n"
              "try:\n    cli.main(['scene'])\nexcept TypeError:\n    pass\n"
              "print(os.environ.get('OMP_WAIT_POLICY'))")


def _policy_seen_by_main(env_value):
    """OMP_WAIT_POLICY after ``cli.main`` starts in a fresh process (its parser replaced by a failure, so
    nothing runs), given the value the process started with (None: unset)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if env_value is not None:
        env["OMP_WAIT_POLICY"] = env_value
    done = subprocess.run([sys.executable, "-c", _READ_BACK], env=env, capture_output=True, text=True, check=True,
                          cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    return done.stdout.strip()


@pytest.mark.parametrize("given, seen", [(None, cli.THREAD_WAIT_POLICY), ("ACTIVE", "ACTIVE")],
                         ids=["unset: passive", "the user's value wins"])
def test_main_sets_the_wait_policy_before_any_command_runs(given, seen):
    assert cli.THREAD_WAIT_POLICY == "PASSIVE"
    assert _policy_seen_by_main(given) == seen
