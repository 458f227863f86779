"""The HTTP API: the FastAPI app over the service, its request and response bodies, and the HTTP edge.

May import the service and everything below it, and the console (which it mounts).
"""
