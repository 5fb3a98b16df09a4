"""Integration and its outcome: the scenario turned into arrays (``fleet``), the DOP853 port
(``dop853``, ``_blas``), ``simulate`` (``simulation``) and the results contract (``results``)."""
