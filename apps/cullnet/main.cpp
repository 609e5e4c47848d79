#include <cstdio>
#include <exception>

#include "commands.h"

int main(int argc, char** argv) {
  CLI::App app{"cullnet: 6-DoF object pose from one RGB image (keypoint proposals + CullNet)"};
  app.require_subcommand(1);
  app.set_version_flag("--version", "cullnet 0.1.0");
  cullnet::app::add_train_kpn_command(app);
  cullnet::app::add_bias_command(app);
  cullnet::app::add_eval_command(app);
  cullnet::app::add_train_cull_command(app);
  cullnet::app::add_infer_command(app);
  cullnet::app::add_info_command(app);
  cullnet::app::add_forward_command(app);
  cullnet::app::add_convert_darknet_command(app);
  cullnet::app::add_synth_command(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // CLI11 reports a misspelt sub-command only as "A subcommand is required": name it.
    if (app.get_subcommands().empty() && !app.remaining().empty()) {
      std::fprintf(stderr, "cullnet: unknown sub-command '%s' (cullnet --help lists them)\n",
                   app.remaining().front().c_str());
      return e.get_exit_code();
    }
    return app.exit(e);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "cullnet: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
