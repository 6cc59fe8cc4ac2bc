"""The cache: content-keyed Zarr stores (:mod:`.cache`: keys, layout, completion, verification),
the stage contract with its one driver (:mod:`.derived`), the locks and atomic replacement of
local stores (:mod:`.locks`) and the files below the Zarr layer (:mod:`.files`)."""
