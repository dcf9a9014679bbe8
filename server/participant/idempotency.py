"""The vocabulary every participant write shares: the acknowledgement, the payload hash, and the
one decision of what a submission is given the rows already stored (stored_verdict).

A stored row with the same client_id and the same payload hash is answered with its original
acknowledgement; any other row under the same client_id or natural key is a conflict (409, the
refused payload kept in submission_conflicts). The UNIQUE constraints are the final guard: an
IntegrityError from a concurrent retry is resolved by looking again, exactly as for a duplicate.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from server.clock import iso


def payload_hash(payload: dict[str, Any]) -> str:
    blob = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class Ack:
    """The 200 answer to a stored response: the same bytes for the first send and every retry.
    A prediction's also reveals the robot's move at that step and the cell it leads to, both
    rebuilt from the stored trajectory (so a retry after a restart gets the same bytes); on a
    trial with state keys (firefighter tank, oriented heading) also the state after the move,
    "next_state", which a maze's acknowledgement never has (docs/api.md "Reveal")."""

    client_id: str
    received_at: str
    robot_action: str | None = None
    next_cell: str | None = None
    next_state: str | None = None

    def as_dict(self) -> dict[str, str]:
        out = {"client_id": self.client_id, "received_at": self.received_at}
        if self.robot_action is not None and self.next_cell is not None:
            out["robot_action"] = self.robot_action
            out["next_cell"] = self.next_cell
            if self.next_state is not None:
                out["next_state"] = self.next_state
        return out

    def revealing(self, robot_action: str, next_cell: str, next_state: str | None = None) -> Ack:
        return Ack(self.client_id, self.received_at, robot_action, next_cell, next_state)


def stored_verdict(
    *,
    by_client_id: Callable[[], Any],
    by_natural_key: Callable[[], Any] | None,
    client_id: str,
    session_id: int,
    submitted_hash: str,
    stored_hash: Callable[[Any], str],
    natural_key: str,
) -> Ack | str | None:
    """What a submission is, given the rows already stored (the lookups run in this order):
    a retry (its original Ack), a conflict (the 409's message) or new (None)."""
    row = by_client_id()
    if row is None and by_natural_key is not None:
        # Under READ COMMITTED a concurrent retry can commit between the two lookups, so the
        # row found by natural key may be this very submission: compare its client_id too.
        row = by_natural_key()
        if row is not None and row.client_id != client_id:
            return f"another response is already stored for {natural_key}"
    if row is None:
        return None
    if row.session_id == session_id and stored_hash(row) == submitted_hash:
        return Ack(row.client_id, iso(row.received_at))
    return "this client_id is already stored with another payload"
