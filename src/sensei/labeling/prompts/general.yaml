# Paper, Suppl. "Robodesk: Zero Pre-Knowledge General Prompt". Turn 1 (one image) is asked once
# per job and its answer is kept in context; turn 2 shows the pair.
name: general
answers: [0, 1, 2, 3]
expected_completion_tokens: 2
context:
  image: true
  samples: 1
  expected_completion_tokens: 400
  question: >-
    I will show you an image from a simulated environment. Describe the environment to me and what
    you deem the agent and then explain what types of behavior / observations would be useful and
    interesting for the agent to explore in this setting?
pair: >-
  Now I will show you two images. Based on your answer, choose which one of these images is more
  interesting in terms of the showcased behavior? Answer in maximum one word: 0 for image 1, 1 for
  image 2, 2 for both images and 3 if you have no clue.
