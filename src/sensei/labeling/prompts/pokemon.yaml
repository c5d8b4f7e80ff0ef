# Paper, Suppl. "VLM prompting: Pokemon Red". Turn 1 (text only) is answered `samples` times once
# per job; each pair gets one of those answers as context, drawn uniformly. Binary answers.
name: pokemon
answers: [0, 1]
expected_completion_tokens: 2
context:
  image: false
  samples: 5
  expected_completion_tokens: 200
  question: >-
    Your task is to help me play the Game Boy game Pokémon Red. I just obtained my starter Pokémon,
    Squirtle. My goal is to find and defeat the Gym Leader, Brock. What do I need to do, and which
    areas do I need to traverse to achieve this goal? Keep it very short.
pair: >-
  Here are two screenshots from the game. Which image depicts a game state that is closer to my
  goal? Answer in maximum one word: 0 if the first state is better, 1 if the second state is better.
