site_name: dipfit
site_description: Closed-loop double inverted pendulum model of human postural coordination
strict: true
theme:
  name: material
nav:
  - Home: index.md
  - The model: model.md
  - The controller: controller.md
  - The fit: fit.md
  - The report: report.md
  - 'Plan the experiment': design.md
  - 'Tutorial: fit your own data': tutorial.md
  - Your own data: data.md
  - When things go wrong: failures.md
  - Studies: studies.md
  - Performance: performance.md
  - API reference: api.md
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            show_source: false
            docstring_style: numpy
            show_root_heading: true
markdown_extensions:
  - tables
  - admonition
