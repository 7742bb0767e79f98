"""What the controllers of a batch declare, written next to its tables for the report.

The report reads tables only and imports no controller; the names a plug-in
declares (``name="spring-damper"`` for
``examples.custom_controller.spring_damper:SPRING_DAMPER``) and whether a
controller renders the steering model (so that the passivity margins apply)
are known only where the controllers are resolved, here at the end of a batch.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any


def controller_declarations(names: Iterable[str]) -> dict[str, dict[str, Any]]:
    """Per controller reference (built-in name or import path): what it declares.

    Returns
    -------
    dict
        ``{reference: {"name": str, "renders_steering_model": bool,
        "uses_update": bool, "description": str}}``.
    """
    from sbw_eval.stack.controllers import declared_name, resolve

    out: dict[str, dict[str, Any]] = {}
    for ref in sorted(set(names)):
        c = resolve(ref)
        out[ref] = {
            "name": declared_name(ref),
            "renders_steering_model": bool(c.renders_steering_model),
            "uses_update": bool(c.uses_update),
            "description": c.description,
        }
    return out


def declarations_text(names: Iterable[str]) -> str:
    """The text of ``controllers.json`` for the controllers ``names``."""
    return json.dumps(controller_declarations(names), indent=2, ensure_ascii=False, sort_keys=True)
