"""The demographics summary of the final questionnaires: n, gender counts, age mean ± SD.

Two populations, because the paper reports its sample before exclusions ("20 participants (4
women; aged 28.9 ± 7.7 years)") and analyses 19: `all` is every session in scope with a final
questionnaire, `included` those of them in Table 1 (no exclusion rule applies). Self-descriptions
are not listed: a rare free text can identify a person; they count under their gender value.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from server.analysis.paper import mean, sd


def _age(value: Any) -> float | None:
    if value is None or value == "":
        return None
    return float(value)


def summarize(finals: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """{n, genders: {value: count}, age: {n, mean, sd, min, max}, age_declined} of these rows."""
    ages = [a for f in finals if (a := _age(f.get("age"))) is not None]
    genders = Counter(str(f.get("gender") or "") for f in finals)
    return {
        "n": len(finals),
        "genders": dict(sorted(genders.items())),
        "age": {
            "n": len(ages),
            "mean": mean(ages),
            "sd": sd(ages),
            "min": min(ages) if ages else None,
            "max": max(ages) if ages else None,
        },
        "age_declined": sum(1 for f in finals if _age(f.get("age")) is None),
    }


def demographics(finals: Sequence[Mapping[str, Any]], included: Collection[str]) -> dict[str, Any]:
    """`analysis.json` `demographics`: {"all": summary, "included": summary}."""
    return {
        "all": summarize(finals),
        "included": summarize([f for f in finals if str(f.get("session_id")) in included]),
    }
