site_name: sbw-eval
site_description: Evaluating steer-by-wire steering feel in traffic
docs_dir: docs
site_dir: site
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
hooks:
  - tools/mkdocs_hooks.py
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
  - pymdownx.superfences
  - pymdownx.details
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            docstring_style: numpy
            show_source: false
            show_root_heading: true
            heading_level: 3
            merge_init_into_class: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: info
nav:
  - Home: index.md
  - Tutorials:
      - Your own feel controller: tutorials/own-controller.md
      - A learned driver: tutorials/learned-driver.md
      - Your own SUMO network: tutorials/sumo-network.md
  - User guide:
      - What the main job does: guide/overview.md
      - Environments: guide/environments.md
      - "Environments: contracts and your own networks": environments.md
      - Drivers: guide/drivers.md
      - Policy bundles: bundles.md
      - Scenarios, batches and the report: guide/scenarios-batch-report.md
      - The whole vehicle: guide/whole-vehicle.md
      - Feel controllers and actuators: guide/controllers.md
      - Plug-in containment: plugins.md
      - Reliability: guide/reliability.md
      - "The batch engine: exit statuses, Ray, cost": batch-engine.md
      - Provenance: provenance.md
  - Reference:
      - Command line: reference/cli.md
      - JSON contract: reference/json.md
      - Per-segment columns: reference/segment-columns.md
      - Table columns: reference/table-columns.md
      - Physics: reference/physics.md
      - The rack-loop margin: rack-loop.md
      - γ bounds: gamma-bounds.md
      - API: reference/api.md
  - Design:
      - Design decisions: design/decisions.md
      - Layout: design/layout.md
      - The road interface: design/road-interface.md
      - Testing: testing.md
  - Results:
      - results/index.md
      - Results of make demo: results/demo.md
      - Report scale: results/report-scale.md
      - Recorded, the studies: results/recorded.md
      - Recorded, the default sweep: results/default-sweep.md
      - Recorded, plug-in controllers: results/plugin-speed.md
