"""One driver per transport of a robot's own sensors and actuator (agents/io.RobotIO): zenoh (the run's bus,
the simulator's robots) and, beside it, any other."""
