site_name: ohil
site_description: One-shot hierarchical imitation learning of compound visuomotor tasks, open and tested.
docs_dir: docs
strict: true
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - tables
  - admonition
  - toc:
      permalink: true
nav:
  - Home: index.md
  - Your own data: own-data.md
  - Results: results.md
  - The method:
      - Simulated benchmark: benchmark.md
      - Demonstration data: data.md
      - Phase predictors and segmentation: segmentation.md
      - Competence ladder: ladder.md
      - Perceive, then act: perception.md
      - "One shot: the demo encoder": one-shot.md
      - DAML: daml.md
      - Composition and compound evaluation: composition.md
      - Training loop: training.md
  - Differences from the paper: differences.md
  - Development: development.md
