"""Modal tests and FRF-based model improvement (``identify update``):
measured FRFs in, modal parameters by EMA, and the response function method
of Lin & Ewins."""
