"""The experiments a run may add beside its main models, each returning its section of the
report: the side-by-side comparison (:mod:`.compare`), the energy sweep (:mod:`.sweep`), the
resolution study (:mod:`.resolution`), the switch study (:mod:`.switches`) and the design
optimization (:mod:`.optimize`)."""
