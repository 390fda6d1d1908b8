"""Network formulations: the feeder as a component of the model, one module per formulation."""
