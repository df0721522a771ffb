"""The best motion a platform can give on a known input: optimal control with the whole input
previewed, every limit a hard constraint, the perceived-cue error as the cost.

``spec`` (the study's ``[optimize]``) -> ``objective`` (the cost, the same number for any run) ->
``stage`` (one sample period of the chain, the model the optimum and the MPC cueing share) ->
``problem`` (the transcription and its solution, window by window; ``optimize_study``: the
optimum as a run, through the same evaluation as ``workbench run``).
"""
