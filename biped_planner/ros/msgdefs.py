"""Moved to biped_planner.bags.msgdefs (shared by ros, sim and analysis); kept for callers."""

from __future__ import annotations

from ..bags.msgdefs import definition_text, message_class, schema_text, type_hash

__all__ = ["definition_text", "message_class", "schema_text", "type_hash"]
