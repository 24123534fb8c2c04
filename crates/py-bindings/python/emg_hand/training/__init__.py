"""Training the engine's networks in PyTorch (the ``train`` extra): ``net`` (a spec as a
PyTorch module), ``windows`` (windows and the simulated data), ``sessions`` (recorded sessions
and their splits), ``loop`` (the training loop), ``scoring`` (accuracy through the engine and the
classical baselines). ``emg_hand.train`` is the command line over them."""
