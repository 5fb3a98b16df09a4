"""What an experiment *is*: the validated :class:`~leaderfollower.scenario.types.Scenario`
(``types``), its TOML files (``toml``) and the scenarios shipped with the package (``bundled``,
files in ``files/``)."""
