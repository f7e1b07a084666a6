"""The pipeline report: ``collect`` reads whatever is materialized under a data root,
``plots`` draws the figures (PNG, embedded as data URIs), ``render`` fills the HTML template
(``templates/``) and writes ``report/index.html`` + ``report/report.json``, ``serve`` serves
it on 127.0.0.1 (``finevla report open``)."""
