"""Calibrating a user's robot from their touches: the flow (:mod:`.flow`) that fits the model
(:mod:`.fit`), passes the result through the plausibility gate (:mod:`.gate`), names the cause of
a refusal (:mod:`.causes`) and records what was found (:mod:`.record`, :mod:`.findings`,
:mod:`.report`)."""
