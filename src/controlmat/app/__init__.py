"""`controlmat serve`: the local web app (FastAPI server, job queue, three.js preview)."""
