# The operator console (console.c serves it at /): plain files, no build
# step. Copied beside the btfd executable, so an uninstalled build serves
# them too (config.c find_console), and installed under datadir.
console_files = ['index.html', 'app.js', 'app.css', 'icon.svg', 'openapi.json']
foreach f : console_files
  configure_file(input : f, output : f, copy : true)
endforeach
install_data(console_files, install_dir : get_option('datadir') / 'btfd' / 'console')
