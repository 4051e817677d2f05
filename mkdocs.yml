# The documentation site: `mkdocs build --strict` (run-tests.sh runs it; `pip install -e ".[docs]"`).
# Laid out as diffrax's and equinox's sites are: Material theme, mkdocstrings' Python handler for
# the API reference (numpydoc docstrings), MathJax for the paper's equations.
site_name: esorl
site_description: ESO-based reinforcement-learning disturbance-rejection control of uncertain nonlinear systems
site_author: esorl contributors
strict: true  # a warning (broken link, missing anchor, unresolved reference) fails the build

theme:
  name: material
  features:
    - navigation.sections  # sections are included in the navigation on the left
    - toc.integrate  # the table of contents is on the left, not a separate column
    - content.code.copy
  palette:
    - scheme: default
      primary: white
      accent: amber
      toggle:
        icon: material/weather-night
        name: Switch to dark mode
    - scheme: slate
      primary: black
      accent: amber
      toggle:
        icon: material/weather-sunny
        name: Switch to light mode
  icon:
    logo: material/sine-wave

validation:  # every broken link or anchor is a warning, and strict turns warnings into failures
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

exclude_docs: |
  *.py
  *.json
  hooks/

hooks:
  - docs/hooks/toml_reference.py  # the TOML reference, generated from the schema at build time
  - docs/hooks/sphinx_roles.py  # the docstrings' :func:`...` roles shown as code

extra_css:
  - stylesheets/extra.css

extra_javascript:
  - javascripts/mathjax.js
  # MathJax is loaded by the reader's browser; the build itself needs no network
  - !ENV [ESORL_MATHJAX_URL, "https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js"]

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - pymdownx.arithmatex:  # LaTeX via MathJax
      generic: true
  - pymdownx.superfences
  - pymdownx.betterem:  # an asterisk inside a word (Θ*, V*(x)) is not emphasis
      smart_enable: all
  - pymdownx.details
  - toc:
      permalink: "¤"
      toc_depth: 3

plugins:
  - search
  - autorefs
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_root_heading: true
            show_root_full_path: true
            show_if_no_docstring: false
            show_signature_annotations: true
            separate_signature: true
            show_source: false
            members_order: source
            heading_level: 3
            filters: ["!^_"]
            merge_init_into_class: true

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Using esorl:
      - The method: method.md
      - Experiment files (TOML): toml.md
      - Changes of the file format: toml-changes.md
      - Command line: cli.md
      - Python: python.md
      - Learning laws: learning.md
      - Data points: points.md
      - The assumptions esorl checks: assumptions.md
      - The observer's health: observer-health.md
      - The plant zoo: zoo.md
      - Ten plants of our own: plants.md
  - Results:
      - Reproducing the paper: reproduction.md
      - Comparison: comparison.md
      - Sampled loop and hardware: sampled.md
      - The controller as C code: export.md
      - Sweeps on a Ray cluster: cluster.md
      - Performance: performance.md
      - Reliability: reliability.md
  - API reference: api.md
  - Development:
      - Tests: testing.md
      - Architecture: architecture.md
  - Citing: citation.md
