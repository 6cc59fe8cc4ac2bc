"""The viable-sets stage (paper Algorithm 1): Q_V and S_V from the map (:mod:`.algorithm`),
computed block by block into a cached store (:mod:`.store`)."""
