"""TEST HOOK: deliberate faults in scene tasks, to test how runners survive them.

It works only under the test suite: ``DATAGEN_FAULT`` is ignored unless
pytest's ``PYTEST_CURRENT_TEST`` is set too (pytest sets it while a test
runs, and the processes a test starts inherit it), so a variable left in a
production environment cannot fail or kill scenes. ``DATAGEN_FAULT`` holds
comma-separated faults:

* ``raise:INDEX``     scene INDEX raises ``InjectedFault`` on every attempt;
* ``exit-once:INDEX`` the first attempt at scene INDEX kills its process with
  ``os._exit`` (a dying worker); it leaves a marker file in the output folder
  so that the retry succeeds, and the retry removes the marker again;
* ``exit:INDEX``      every attempt at scene INDEX kills its process (a scene
  that always kills its worker, until the scheduler gives it up).

The variable is read once, by the client (``from_environment``), and the
parsed ``Fault`` travels with every task, so a long-lived cluster whose
workers started before the variable was set still injects it.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from datagen.errors import UserError
from datagen.io.atomic import TEMP_PREFIX

ENVIRONMENT_VARIABLE = "DATAGEN_FAULT"
#: Set by pytest while a test runs; without it the hook is off.
TEST_SUITE_VARIABLE = "PYTEST_CURRENT_TEST"
#: The exit status of a worker killed by ``exit-once``.
EXIT_STATUS = 70


class InjectedFault(RuntimeError):
    """The exception ``raise:INDEX`` raises."""


@dataclass(frozen=True)
class Fault:
    raise_on: frozenset = frozenset()
    exit_once_on: frozenset = frozenset()
    exit_on: frozenset = frozenset()

    def inject(self, out: str, index: int) -> None:
        """Called at the start of each scene task: raise or exit if ``index`` is targeted."""
        if index in self.raise_on:
            raise InjectedFault(f"{ENVIRONMENT_VARIABLE} asks scene {index} to fail")
        if index in self.exit_on:
            os._exit(EXIT_STATUS)
        if index in self.exit_once_on:
            # A .tmp- name: a rerun's cleanup removes it if a test leaves it behind.
            marker = Path(out) / f"{TEMP_PREFIX}fault-exit-once-{index:06d}"
            if marker.exists():
                marker.unlink()
                return
            marker.touch()
            os._exit(EXIT_STATUS)


def from_environment() -> Fault | None:
    """The faults ``DATAGEN_FAULT`` asks for, or None when it is unset, empty or not under pytest."""
    text = os.environ.get(ENVIRONMENT_VARIABLE, "").strip()
    if not text or TEST_SUITE_VARIABLE not in os.environ:
        return None
    kinds = {"raise": set(), "exit-once": set(), "exit": set()}
    for item in text.split(","):
        kind, _, index = item.strip().partition(":")
        if kind not in kinds or not index.isdigit():
            raise UserError(f"{ENVIRONMENT_VARIABLE}={text!r}: use raise:INDEX, exit-once:INDEX or "
                            "exit:INDEX, comma-separated (a test hook; unset it for real builds)")
        kinds[kind].add(int(index))
    return Fault(*(frozenset(kinds[kind]) for kind in ("raise", "exit-once", "exit")))
