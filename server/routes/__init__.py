"""HTTP routes: pages (GET /) and the participant API; the admin's routers live beside them."""
