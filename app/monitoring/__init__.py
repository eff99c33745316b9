"""Pure long-term analytics (numpy/pandas): trends, confidence bands, alert rules, forecasts."""
