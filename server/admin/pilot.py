"""Pilot links: a researcher's own test runs, marked `sessions.pilot`, kept out of the balance
(and, on the analysis side, of the counts and exports). The link carries its own participant id
and a signed, expiring token naming it (server/participant/links.py)."""

from __future__ import annotations

from server.deps import Services


def create_pilot_link(services: Services, slug: str = "") -> dict[str, str]:
    """POST /api/admin/pilot-links: {"url": "/?participant=pilot-…&pilot=TOKEN"}; a study's
    (POST /api/admin/studies/{slug}/pilot-links): {"url": "/s/{slug}/?participant=…"}."""
    return {"url": services.links.pilot_link(slug)}
