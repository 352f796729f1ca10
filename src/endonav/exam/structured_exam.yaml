# The structured three-pass nasal endoscopy (paper, "Validation Procedure"),
# run once per nostril. Commands name no side: the examination's current side
# is used, and every command goes through the same interpreter a surgeon's
# words do.
name: structured three-pass nasal endoscopy
passes:
  - name: nasal cavity
    description: overall nasal-cavity inspection including floor, septum and roof
    commands:
      - inspect the inferior turbinate
      - look at the floor of the nose
      - inspect the inferior meatus
      - look at the septum
      - look up toward the roof
  - name: middle turbinate and middle meatus
    description: middle turbinate and the middle-meatus region
    commands:
      - inspect the middle turbinate
      - inspect the middle meatus
  - name: posterior nasal cavity
    description: posterior nasal cavity, nasopharynx and Eustachian tube
    commands:
      - go to the choana
      - inspect the nasopharynx
      - inspect the Eustachian tube
