"""The goal editor: in-context FLUX-Fill with inversion and observation-structure injection (paper section 3.3).

Modules (imported directly, so that light users such as the goal cache do not pull in diffusers):
- pipeline.py   GoalEditor, InjectionSchedule, StructureInjection, load_pipeline
- embedded.py   build_embedded_pipeline: tiny configs of the FLUX-Fill classes
- pretrain.py   train_editor_base (stage editor_pretrain)
- lora.py       train_editor_lora (stage editor_lora)
- susie.py      train_susie, SusieEditor (the `susie` goal source)
- sources.py    build_source, SourceContext, SOURCES (the goal sources)
- data.py       load_triples, Triples
- prompt.py, diptych.py, tokenizers.py, training.py, io.py: the pieces
"""
