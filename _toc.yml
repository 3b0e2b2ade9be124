# Table of contents: chapters in reading order.
format: jb-book
root: book/intro
parts:
  - caption: For authors
    chapters:
      - file: book/CONTRIBUTING
