"""Environments: gymnasium ids, the paper's Atari pipeline (`paper_atari`) and gymnasium's
(`gymnasium_atari`), the test environments (`testing`) and behaviour characterisations
(`behaviour`). Above the config schema, below the policies."""
