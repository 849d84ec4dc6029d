"""The deploy path (docs/design.md §9): CAN message set, estimator, safety supervisor, deploy loop, HIL car."""
