"""What a run is asked to do: the structured-config schemas (:mod:`.schema`), the checked
description of one model run (:mod:`.spec`), where models (:mod:`.model_registry`) and stages
(:mod:`.registry`) come from, and the one-line configuration error (:mod:`.errors`)."""
