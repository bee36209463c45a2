"""PAM bench characterization: the paper's static fit and its hysteresis tests, from bench data.

Pure numerics (no files, no figures):

* :mod:`.surface`: polynomial force surfaces F(pressure, contraction) of any degree pair, their
  least-squares fit, the paper's degree sensitivity table and its choice of an invertible fit,
  and the embedding of a chosen fit into the model's polynomial (controller/model/pam.py).
* :mod:`.cycles`: hysteresis cycles of the dynamic test: segmentation, loop widths, whether each
  cycle completed, and the fitted half-width of the hysteresis form of controller/sim/effects.py.
* :mod:`.model`: a physically based bench (Tondu-Lopez McKibben muscle, braid friction, a
  flow-limited regulator, load-cell, pressure-sensor and potentiometer noise) that writes bench
  data in the FORMATS.md layouts, so the workflow runs on a fresh machine.

Files and figures: :mod:`.files` (reading and writing bench files, parameter files, reports) and
:mod:`.figures` (matplotlib).
"""
