"""The eight tactile LIBERO-90 tasks of the paper: the suite and each task's description.

A leaf module (it imports nothing of the project): ``tasks.registry`` names and
parses tasks from this table and ``tasks.libero_env`` validates its task id
against it, so neither of the two imports the other at load time and
``registry.make_env`` can import the env without an import cycle.
"""

from __future__ import annotations

# libero_90 index -> short description (benchmark order, see shared/STACK.md).
TACTILE_LIBERO_90: dict[int, str] = {
    58: "pick up the ketchup and put it in the tray",
    69: "put the chocolate pudding to the left of the plate",
    61: "pick up the chocolate pudding and put it in the tray",
    77: "pick up the book and place it in the back compartment of the caddy",
    55: "pick up the alphabet soup and put it in the tray",
    21: "turn on the stove and put the frying pan on it",
    56: "pick up the butter and put it in the tray",
    20: "turn on the stove",
}
SUITE = "libero_90"
