"""report.json's measures (:mod:`.measures`) and report.md's sections: one model
(:mod:`.model`), a comparison (:mod:`.comparison`), the robust sets (:mod:`.robust`), beside
the paper (:mod:`.paper`), the experiments (:mod:`.experiments`); shared wording in
:mod:`.text`. The registered stages write their own sections (their ``report.py``)."""
