"""Where the work runs: the Dask client (:mod:`.cluster`), a transition store as row blocks on
the workers (:mod:`.map_blocks`), the driver's threads (:mod:`.threads`) and the progress
switch (:mod:`.progress`)."""
