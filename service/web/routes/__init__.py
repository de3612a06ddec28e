"""HTTP routers, one module per area; ``service.web.app`` includes them."""
