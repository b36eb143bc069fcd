"""The C&R analyser (METHODS.md sections 7 and 8), one measure family per module.

* :mod:`crbridge.analysis.rga` - ``rga``, ``drga``, ``rga_number``, ``condition_number``
* :mod:`crbridge.analysis.disturbance` - ``disturbance_cost``, ``dc_map``, ``uncontrolled_offset``,
  ``disturbance_condition_number``
* :mod:`crbridge.analysis.pairing` - ``niederlinski``, ``recommend_pairing``
* :mod:`crbridge.analysis.tuning` - ``imc_pi``, ``simc_pi``

The public names are exported lazily from :mod:`crbridge`; nothing is imported here so that
``import crbridge`` stays light.
"""
