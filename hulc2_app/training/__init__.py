"""What training any model needs: its settings, device, processes, schedule, progress lines and run folder."""
