"""Operating a schedule: the finite fleet, forecasts, risk limits and the receding horizon."""
