site_name: longtail_contrast
site_description: Long-tail trajectory prediction components from the SAIL paper, for PyTorch.

theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy

markdown_extensions:
  - admonition
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.superfences
  - pymdownx.highlight
  - toc:
      permalink: true
  - tables

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            members_order: source
            merge_init_into_class: true
            show_signature_annotations: true

nav:
  - Home: index.md
  - Install: install.md
  - Conventions: conventions.md
  - Distributed training: distributed.md
  - Components:
      - Momentum: components/momentum.md
      - AMCL: components/amcl.md
      - FDCL: components/fdcl.md
      - EFC: components/efc.md
      - Sampler: components/sampler.md
      - Attributes: components/attributes.md
      - Attribute heads: components/heads.md
      - Augmentation: components/augment.md
      - Metrics and tables: components/metrics.md
  - Examples:
      - The SAIL example: examples/index.md
      - Model and losses: examples/model.md
      - Data: examples/data.md
      - Report: examples/report.md
  - Integrations: integrations.md
  - Performance: performance.md
  - API reference: api.md
