"""The engine of an invocation: its plan (:mod:`.plan`, checked by :mod:`.checks`), each
model's stages downstream of its transition map (:mod:`.analysis`) and the run's figures
(:mod:`.run_figures`)."""
