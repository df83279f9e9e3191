"""The goal editor: in-context FLUX-Fill with inversion and observation-structure injection (paper section 3.3).

Public API:
- GoalEditor, load_pipeline, InjectionSchedule      (pipeline.py)
- build_embedded_pipeline                           (embedded.py: tiny configs of the same classes)
- train_editor_base / train_editor_lora / train_susie (pretrain.py, lora.py, susie.py)
- load_triples, Triples                             (data.py)
- build_source, SourceContext, SOURCES              (sources.py; the goal cache lives in gift_core/goals.py)
"""

from gift_core.editor.data import Triples, load_triples
from gift_core.editor.embedded import build_embedded_pipeline
from gift_core.editor.lora import train_editor_lora
from gift_core.editor.pipeline import GoalEditor, InjectionSchedule, load_pipeline
from gift_core.editor.pretrain import train_editor_base
from gift_core.editor.prompt import PROMPT_TEMPLATE, format_prompt
from gift_core.editor.sources import SOURCES, GoalRequest, SourceContext, build_source
from gift_core.editor.susie import train_susie

__all__ = ["GoalEditor", "GoalRequest", "InjectionSchedule", "PROMPT_TEMPLATE", "SOURCES", "SourceContext",
           "Triples", "build_embedded_pipeline", "build_source", "format_prompt", "load_pipeline", "load_triples",
           "train_editor_base", "train_editor_lora", "train_susie"]
