"""Time signals with exact derivatives: safe expressions of t compiled to stack programs evaluated
with dual numbers, recorded tables as cubic splines, and the reference velocities of eq (4)."""
