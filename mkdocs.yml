site_name: mtaps-jax
site_description: A differentiable JAX simulator of marine lifting of a slender-beam payload with a multi-tagline anti-sway and positioning system
docs_dir: docs
strict: true
exclude_docs: |
  _hooks.py
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
hooks:
  - docs/_hooks.py
plugins:
  - search
  - mkdocs-jupyter:
      include: ["*.ipynb"]
      execute: false
      include_source: true
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: null
            show_source: false
            show_root_heading: true
            members_order: source
            filters: ["!^_"]
            show_signature_annotations: false
            heading_level: 2
nav:
  - Home: index.md
  - The command line and its jobs: cli.md
  - The model: model.md
  - Presets: presets.md
  - Seas: seas.md
  - Identification: identification.md
  - Tuning: tuning.md
  - Operability: operability.md
  - The paper reproduced: reproduction.md
  - Performance: performance.md
  - Reliability: reliability.md
  - Data: data.md
  - Notebooks:
      - Identification on synthetic records: repo/identification/01_synthetic_records.ipynb
      - Table 2 as an identification problem: repo/identification/02_table2.ipynb
      - Tuning the full-scale gains: repo/tuning/01_tune_full_scale.ipynb
  - API reference:
      - The public names: api/index.md
      - Model: api/model.md
      - Seas: api/sea.md
      - Analysis: api/analysis.md
      - Identification: api/identification.md
      - Tuning: api/tuning.md
      - Figures: api/viz.md
      - The paper: api/paper.md
  - Results:
      - Benchmarks: repo/benchmarks/RESULTS.md
      - The reproduction's report: repo/mtaps_jax/resources/report/README.md
