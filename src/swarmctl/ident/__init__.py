"""System identification of the vertical axis (paper Sec. "System Identification").

One module per concept, pure numpy/scipy except :mod:`~swarmctl.ident.logs` (reads files) and
:mod:`~swarmctl.ident.plots` (writes figures); equations (I1)-(I17) are in
``docs/identification.md``.

=================  ==========================================================================
module             concept
=================  ==========================================================================
``statespace``     discrete innovation-form model, simulation, prediction, initial state
``pbsid``          PBSID_opt, closed-loop subspace identification, order from singular values
``n4sid``          open-loop N4SID, kept to show the closed-loop bias PBSID_opt avoids
``delay``          input delay by a whole-sample scan of the one-step prediction error
``conversion``     discrete to continuous time (ZOH / Tustin inverse), transfer function
``reduction``      balanced residualization to a chosen order
``frequency``      non-parametric ``G(j w) = S_ry / S_ru`` with the excitation as instrument
``validation``     VAF of the simulated output
``excitation``     PRBS / multisine design for a band and an amplitude
``dataset``        uniform resampling of log samples, estimation / validation split
``logs``           swarmctl CSV and PX4 ULog readers
``pipeline``       the whole ``swarmctl identify`` computation as one function
``plots``          the figures of ``swarmctl identify``
=================  ==========================================================================
"""
