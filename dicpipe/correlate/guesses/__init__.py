"""Initial-guess strategies of :func:`dicpipe.correlate.pipeline.correlate_pair`, one per module.

Each works on a :class:`~dicpipe.correlate.guesses.state.GuessState` through one interface,
``start(state, ...) -> bool`` (True: its start is kept):

- :mod:`~dicpipe.correlate.guesses.search`: integer ZNCC search around a uniform guess;
- :mod:`~dicpipe.correlate.guesses.seeded`: whole-image seeds and reliability-guided propagation;
- :mod:`~dicpipe.correlate.guesses.features`: one affine map from matched keypoints;
- :mod:`~dicpipe.correlate.guesses.initial_field`: the fields measured before (a sequence).
"""
