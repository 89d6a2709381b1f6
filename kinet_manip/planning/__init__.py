"""Planning pushes toward a goal image: candidate sampling, planners and the closed loop."""
