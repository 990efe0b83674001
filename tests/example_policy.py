"""An example threshold policy in one file (docs/method.md §13, "Adding a policy").

HALF_LIMIT: EFFECTIVE_MASS judged against half the force limit, a more cautious setting. Importing
this module registers it; it has no numpy twin, so ``skinjax serve`` runs its jitted batch function.
tests/test_policy_registry.py imports it and unregisters it afterwards.
"""
from __future__ import annotations

import dataclasses

from skinjax import policies


def half_limit(inp: policies.PolicyInputs, params: policies.PolicyParams) -> policies.PolicyOutput:
    """ISO/TS 15066 estimate with Khatib's mass (§5.4), levels against F_lim / 2."""
    return policies.effective_mass(inp, dataclasses.replace(params, force_limit_n=0.5 * params.force_limit_n))


POLICY = policies.register(policies.Policy("half_limit", half_limit, doc="EFFECTIVE_MASS against half the limit"))
