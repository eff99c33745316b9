"""REST API: FastAPI routers, pydantic schemas, dependencies, auth."""
