# The documentation site: `make docs` builds it into site/ (`mkdocs build --strict`, also in CI);
# `.venv/bin/mkdocs serve` previews it. The API reference is generated from the docstrings at
# build time (docs/hooks/api_pages.py): one page per module or subpackage of jgppn.
site_name: jgppn
site_description: Gated Path Planning Networks (ICML 2018) in JAX/Flax
docs_dir: docs
exclude_docs: |
  hooks/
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
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true
hooks:
  - docs/hooks/api_pages.py
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: ["."]
          options:
            docstring_style: null
            extensions:
              - docs/hooks/griffe_roles.py:SphinxRoles
            show_source: false
            show_root_heading: true
            show_signature_annotations: true
            separate_signature: true
            members_order: source
            filters: ["!^_"]
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The models: models.md
  - "GPPN's successors": successors.md
  - Training and sweeps: training.md
  - Seed studies: seed-studies.md
  - Reproducing the paper: reproduction.md
  - Results: results.md
  - 3D ViZDoom: 3d.md
  - Pretrained planners: pretrained.md
  - The authors' code: authors-code.md
  - Conventions: conventions.md
  - Notebooks: notebooks.md
  - On a GPU: gpu.md
  - Performance: performance.md
  - Performance notes: performance-notes.md
