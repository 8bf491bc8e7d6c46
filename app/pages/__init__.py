"""View helpers for the browser pages: templates, formatting, page queries, chart figures.

Routes (app/routes/pages*.py) stay thin: they call a page query here, then render a template.
"""
