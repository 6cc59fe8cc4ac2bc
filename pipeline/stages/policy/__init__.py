"""The robust-policy stage (beyond the paper): per state the action that tolerates the most
action noise under the invariant guarantee, exported as a lookup table with a numpy-only
evaluator (:mod:`.table`), and checked in closed loop through the model's own kernel
(:mod:`.algorithm`, :mod:`.store`, :mod:`.figure`, :mod:`.config`, :mod:`.stage`)."""
