"""Many runs of a scenario: Monte-Carlo studies over initial conditions (``montecarlo``)."""
