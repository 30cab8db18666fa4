site_name: jaxwork
site_description: Minimal-work grasp quality for deformable hollow objects (Xu et al., ICRA 2020), in JAX.
docs_dir: docs
# CI builds into a temporary folder (`.ci/run`: mkdocs build --strict --site-dir ...); a local `mkdocs build`
# writes site/, which git ignores.
site_dir: site
theme:
  name: material
  features:
    - content.code.copy
    - navigation.sections
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.arithmatex
plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: [.]
          options:
            # The docstrings are Google-style with numpy-ish touches and single-backtick cross references
            # (rendered as code).
            docstring_style: google
            docstring_options:
              warn_unknown_params: false
              warn_missing_types: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            members_order: source
            filters: ["!^_"]
            heading_level: 1
nav:
  - Home: index.md
  - The pipeline: pipeline.md
  - Metrics: metrics.md
  - Command line: cli.md
  - Batch datasets: batch.md
  - The viewer: viewer.md
  - Your own gripper, grasps and object: byo.md
  - The physics oracle: oracle.md
  - Evaluation: evaluation.md
  - "Protocol: does any metric predict?": protocol.md
  - "Protocol: ACRONYM's mug": protocol-acronym-mug.md
  - Benchmarks: benchmarks.md
  - API reference:
      - Overview: api/index.md
      - jaxwork.objects: api/objects.md
      - jaxwork.stiffness: api/stiffness.md
      - jaxwork.gripper: api/gripper.md
      - jaxwork.contact: api/contact.md
      - jaxwork.friction: api/friction.md
      - jaxwork.limit_surface: api/limit_surface.md
      - jaxwork.metrics: api/metrics.md
      - jaxwork.tasks: api/tasks.md
      - jaxwork.sampling: api/sampling.md
      - jaxwork.scoring: api/scoring.md
      - jaxwork.refinement: api/refinement.md
      - jaxwork.searching: api/searching.md
      - jaxwork.batch: api/batch.md
      - jaxwork.viz: api/viz.md
      - jaxwork.view: api/view.md
      - jaxwork.view_scene: api/view_scene.md
      - jaxwork.pipeline: api/pipeline.md
      - jaxwork.solver: api/solver.md
      - jaxwork.io: api/io.md
      - jaxwork.grasp_formats: api/grasp_formats.md
      - jaxwork.evaluate: api/evaluate.md
