"""The web shell: create_app(), routes, schemas, templating."""
