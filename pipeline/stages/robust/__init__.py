"""The robust-sets stage (paper Algorithm 2): Q_R and S_R under bounded action noise
(:mod:`.algorithm`), every noise level and the noise threshold at once from the margin
(:mod:`.margin`), and their cached stores (:mod:`.store`)."""
