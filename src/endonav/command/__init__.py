"""Command stage: text or speech to validated visualization objectives."""

from endonav._exports import lazy_exports

__all__ = [
    "LLMConfig", "Objective", "Region", "interpret_llm", "objective_json_schema", "transcribe",
]

__getattr__, __dir__ = lazy_exports(__name__, globals(), {
    "endonav.command.objective": ("Objective", "Region", "objective_json_schema"),
    "endonav.command.speech": ("transcribe",),
    "endonav.command.llm": ("LLMConfig", "interpret_llm"),
})
