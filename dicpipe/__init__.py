"""dicpipe: an open, scriptable Digital Image Correlation pipeline.

Stages (each also a file-to-file command of the ``dicpipe`` CLI):

- :mod:`dicpipe.simulate` renders speckle image pairs with an exact ground truth
  (the DISTRESS simulator of Hassan, Dyskin & MacNish);
- :mod:`dicpipe.correlate` measures displacement (Basic DIC, Extended DIC);
- :mod:`dicpipe.strain` turns displacement into strain;
- :mod:`dicpipe.score` scores a measurement against the truth.
"""

__version__ = "0.1.0"
