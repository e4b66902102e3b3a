"""The networks: 3D Voxel VQGAN (encoder, quantiser, decoder), 3D PatchGAN, the 2.5D
perceptual loss with a project-defined VGG-16, and the mini-GPT over codebook tokens."""
