# Paper, Suppl. "VLM prompting: Robodesk". Single turn; the two images follow the text.
name: robodesk
answers: [0, 1, 2, 3]
expected_completion_tokens: 2
pair: >-
  Here are two images in a simulated environment with a robot in front of a desk. Your task is to
  pick between these images based on how interesting they are. Which image is more interesting in
  terms of the showcased behavior? For context following points would constitute interestingness:
  (1) The robot is currently holding an object in its gripper. (2) The robot is pushing an object
  around or pushing a button or opening the drawer or interacting with entities on the desk. (3)
  Objects on the desk are in an interesting configuration: e.g. a stack. Being far away from the
  desk with the robot arm retracted or just stretching your arm without interactions, is a sign the
  image is not interesting. Answer in maximum one word: 0 for image 1, 1 for image 2, 2 for both
  images and 3 if you have no clue.
