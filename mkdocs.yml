site_name: vpp4dc
site_description: Depth completion as virtual stereo (VPP4DC)
docs_dir: docs
site_dir: build/site
strict: true
# broken anchors (#section) fail the strict build too
validation:
  anchors: warn
exclude_docs: |
  make_figures.py
  hooks/
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
    - navigation.top
    - toc.follow
extra_css:
  - stylesheets/extra.css
hooks:
  - docs/hooks/plugin_options.py
markdown_extensions:
  - admonition
  - attr_list
  - def_list
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
      pygments_lang_class: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
  - Choosing the virtual baseline: choosing-the-baseline.md
  - Glossary: glossary.md
  - Architecture: architecture.md
  - Command line: cli.md
  - Datasets: datasets.md
  - Dataset-scale runs: scale.md
  - File formats: formats.md
  - Writing a plugin: plugins.md
  - OpenCV matchers: opencv-matchers.md
  - Torch matchers: torch.md
  - ONNX export and runtime: onnx.md
  - Performance: performance.md
  - Training: training.md
  - Shipped weights: weights.md
  - Tuning: tuning.md
  - Robustness: robustness.md
  - API reference:
      - Overview: api.md
      - Plugin options: api/options.md
      - vpp4dc (top level): api/top-level.md
      - geometry: api/geometry.md
      - projection: api/projection.md
      - matching: api/matching.md
      - completion: api/completion.md
      - datasets: api/datasets.md
      - evaluation: api/evaluation.md
      - runs: api/runs.md
      - training: api/training.md
      - testing: api/testing.md
      - errors, io, visualize: api/shared.md
      - plugins (torch, onnx): api/plugins.md
plugins:
  - search
  - autorefs:
      resolve_closest: true
  - mkdocstrings:
      handlers:
        python:
          paths: [., plugins/vpp4dc-torch, plugins/vpp4dc-onnx]
          options:
            docstring_style: google
            docstring_options:
              returns_named_value: false
              returns_multiple_items: false
              ignore_init_summary: true
            merge_init_into_class: true
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            heading_level: 2
            members_order: source
            filters: ["!^_"]
