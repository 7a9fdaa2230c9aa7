site_name: vpp4dc
site_description: Depth completion as virtual stereo (VPP4DC)
docs_dir: docs
site_dir: build/site
strict: true
theme:
  name: material
nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The method: method.md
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
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [., plugins/vpp4dc-torch, plugins/vpp4dc-onnx]
          options:
            docstring_style: google
            show_source: false
            show_root_heading: true
            members_order: source
