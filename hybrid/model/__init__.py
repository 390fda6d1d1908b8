"""The optimisation model: the builder, the components it is made of, the network formulations,
the pure CasADi maths, the start point and the read-back of a solution."""
