"""The deploy path (DESIGN §9): CAN message set, estimator, safety supervisor, deploy loop, HIL car."""
