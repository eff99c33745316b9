"""Dashboard pages and plotly figure builders."""
