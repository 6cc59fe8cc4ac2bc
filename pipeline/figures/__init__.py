"""What every figure shares: the style and printed widths (:mod:`.style`), the axes' labels
and units from the model (:mod:`.labels`), the cache of drawn figures (:mod:`.cache`), the
comparison and optimization figures (:mod:`.comparison`, :mod:`.pso`) and plots of stored
results on axes of one's own (:mod:`.plotting`). A stage's own figures are in its folder."""
