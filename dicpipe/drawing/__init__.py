"""Every picture dicpipe draws.

- :mod:`dicpipe.drawing.maps`: colour maps of a grid field over the reference image, and
  PNG writing (OpenCV);
- :mod:`dicpipe.drawing.star_curve`: the DIC Challenge star's amplitude against period
  (OpenCV);
- :mod:`dicpipe.drawing.plots`: line plots of a metric against a parameter from a score
  table (matplotlib, optional).

Which maps a score run makes (their titles, the errors they show) is
:mod:`dicpipe.score.maps`.
"""
