"""Reports: Markdown tables, HTML through markdown-it-py, figures."""
