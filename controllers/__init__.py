"""Pure numerics: vehicle model, human planner, AV controllers, IDM, closed loop, metrics."""
