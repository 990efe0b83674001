"""One rollout as composed stages over 100 Hz control ticks, shared by both physics backends.

``types`` holds the config, the parameters (grouped by stage) and every state; one module per
stage (``task``, ``contact``, ``thresholds``, ``detection``, ``reaction``, ``human``, ``metrics``)
has ``init`` and ``update(sub, inputs, params, system) -> (sub, events)``: ``inputs`` a NamedTuple
built by name, ``params`` the stage's group of ``RolloutParams`` (None where it has none), ``system``
the ``skinjax.system.System`` (its ``variant`` says where the authors' behaviour differs, its
``estimation`` the policies' rules, its ``sensing`` which detection runs, each chosen once);
``step`` composes them.
"""
from skinjax.rollout.metrics import METRIC_COLUMNS, Record, record, results
from skinjax.rollout.step import TRACE_FIELDS, init, step, time_limit, trace_row
from skinjax.rollout.types import (
    PAPER_REACTIONS,
    REACTIONS,
    HumanCmd,
    Mode,
    Reaction,
    RolloutParams,
    SimConfig,
    State,
    TickSensors,
)

__all__ = ["METRIC_COLUMNS", "PAPER_REACTIONS", "REACTIONS", "TRACE_FIELDS", "HumanCmd", "Mode", "Reaction", "Record",
           "RolloutParams", "SimConfig", "State", "TickSensors", "init", "record", "results", "step", "time_limit",
           "trace_row"]
