# The API reference of udejax, rendered from its docstrings (mkdocstrings).
#
#   pip install -e ".[docs]"
#   mkdocs build --strict     # into site/
#   mkdocs serve              # http://127.0.0.1:8000, rebuilt on each edit
#
# Only docs/api/ is built: the other pages of docs/ are read on GitHub, and
# link to files outside docs/ (benchmarks/, tests/) that a site would not
# hold. tests/test_api_reference.py builds this with --strict, so that a
# warning (an unresolved [text][udejax.name] cross-reference, a missing
# page, a broken link) fails the tests.
site_name: udejax API reference
site_description: The public API of udejax, from its docstrings.
docs_dir: docs/api
site_dir: site
# The griffe extension beside the pages is no page.
exclude_docs: |
  *.py
  __pycache__/
theme:
  name: mkdocs
  # The built-in theme's highlight.js comes from a CDN unless switched off:
  # nothing is fetched.
  highlightjs: false

nav:
  - udejax: index.md
  - udejax.plant: plant.md
  - udejax.plant.models: plant.models.md
  - udejax.controller: controller.md
  - udejax.schedules: schedules.md
  - udejax.metrics: metrics.md
  - udejax.analysis: analysis.md
  - udejax.tune: tune.md
  - udejax.export: export.md
  - udejax.batch: batch.md
  - udejax.plotting: plotting.md

validation:
  nav:
    omitted_files: warn
    not_found: warn
    absolute_links: warn
  links:
    not_found: warn
    anchors: warn
    absolute_links: warn
    # Also a docstring whose prose Markdown reads as a link, as in
    # ``f[j](s)`` written without backticks: the page would link to "s".
    unrecognized_links: warn

markdown_extensions:
  - toc:
      permalink: true

plugins:
  - search
  - autorefs
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          # No inventories: nothing is fetched at build time.
          inventories: []
          options:
            # Read from the sources (static analysis), but for the names that
            # udejax, udejax.controller and udejax.tune export lazily
            # (udejax/_lazy.py), which docs/api/lazy_exports.py finds by
            # importing them.
            extensions:
              - docs/api/lazy_exports.py
            # The docstrings are prose with ``code``, not Google/NumPy sections.
            docstring_style: null
            # Each module's __all__, in its order, and nothing else.
            filters: public
            members_order: __all__
            show_submodules: false
            show_if_no_docstring: true
            show_root_heading: true
            show_root_full_path: true
            heading_level: 1
            show_source: false
            show_bases: true
            show_signature: true
            show_signature_annotations: true
            separate_signature: true
            merge_init_into_class: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
