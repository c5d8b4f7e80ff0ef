# Paper, Suppl. "VLM prompting: MiniHack". {inventory} is one of the four sentences below, chosen by
# the pair's "picked up an item" flags (vector[flag_index] > 0.5) in presentation order.
name: minihack
answers: [0, 1, 2, 3]
expected_completion_tokens: 200
inventory:
  flag_index: 0
  first: The first agent has a key named The Master Key of Thievery in their inventory.
  second: The second agent has a key named The Master Key of Thievery in their inventory.
  both: Both agents have a key named The Master Key of Thievery in their inventory.
  none: Both agents have no items in their inventory.
pair: |-
  Your task is to help play the video game MiniHack. MiniHack is a roguelike game where an agent needs to navigate through rooms and escape a dungeon. For succeeding in the game, finding items, collecting items and exploring new rooms is crucial. Images are egocentric around the agent, who is standing on a dotted blue floor. Your task is to pick between two game states, composed of images and an inventory descriptions, based on how interesting and useful they are.

  Is there any difference between the first and second game state in terms of how interesting it is? The images depict the current view. {inventory}

  Think it through and then answer in maximum one word: 0 if the first state is more interesting, 1 if the second state is more interesting, 2 if both states are interesting and 3 if nothing is interesting or you are very unsure.
